"""A fleet across hosts: the fleet file (common/network/placement.py), its credentials per host,
and the command line's checks. The fleet on real links between hosts is tests/test_hosts.py."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from flotilla.common.network import access
from flotilla.common.network.placement import PlacementError, one_host, parse_placement, peer_links
from flotilla.common.scenario.scenario import Scenario
from flotilla.launch.security.credentials import CredentialsError, host_credentials, write_fleet
from tests.cli_helpers import flotilla

TWO_HOSTS: dict[str, Any] = {
    "port": 17000,
    "hosts": {
        "alpha": {"address": "10.0.0.1", "vessels": [0, 1]},
        "bravo": {"address": "10.0.0.2", "vessels": [2, 3, 4]},
    },
}


def test_every_process_has_an_endpoint_on_its_host(paper: Scenario) -> None:
    p = parse_placement(TWO_HOSTS | {"link": "tcp"}, paper.formation)
    assert p.coordinator == "alpha"  # the leader's host, by default
    assert p.endpoint("leader", tls=True) == "tls/10.0.0.1:17010"
    assert p.endpoint("vessel-3", tls=False) == "tcp/10.0.0.2:17013"
    assert p.endpoint(access.LAUNCHER, tls=True) == "tls/10.0.0.1:17000"
    assert p.endpoint(access.OBSERVER, tls=True) == "tls/10.0.0.1:17001"
    assert p.subjects_on("bravo") == ["vessel-2", "vessel-3", "vessel-4"]
    assert p.subjects_on("alpha") == ["leader", "vessel-1", "launcher", "observer"]
    assert p.addresses()["vessel-4"] == "10.0.0.2"


def test_across_hosts_every_link_is_quic_with_the_state_in_its_datagrams(
    paper: Scenario,
) -> None:
    """A fleet file's default link: QUIC (TLS 1.3 inside), whether or not the caller asks for
    TLS, with mixed reliability: best-effort samples in datagrams, reliable ones in streams."""
    p = parse_placement(TWO_HOSTS, paper.formation)
    assert p.link == "quic"
    for tls in (True, False):
        assert p.endpoint("leader", tls) == "quic/10.0.0.1:17010?mixed_rel=1"
    assert set(peer_links(p, paper.formation, 4, tls=True)) == {
        "quic/10.0.0.2:17012?mixed_rel=1", "quic/10.0.0.2:17013?mixed_rel=1",
        "quic/10.0.0.1:17010?mixed_rel=1",  # the leader: mission/accepted
        "quic/10.0.0.1:17001?mixed_rel=1", "quic/10.0.0.1:17000?mixed_rel=1",
    }


def test_a_vessel_dials_its_in_neighbours_the_observer_and_the_launcher(
    paper: Scenario,
) -> None:
    p = parse_placement(TWO_HOSTS | {"link": "tcp"}, paper.formation)
    links = peer_links(p, paper.formation, 4, tls=True)
    expected = [p.endpoint(access.subject(j), True) for j in paper.formation.in_neighbours(4)]
    leader = p.endpoint(access.subject(0), True)  # every follower hears mission/accepted
    assert links == [*expected, leader, "tls/10.0.0.1:17001", "tls/10.0.0.1:17000"]
    no_observer = parse_placement(TWO_HOSTS | {"observer": False, "link": "tcp"},
                                  paper.formation)
    assert "tls/10.0.0.1:17001" not in peer_links(no_observer, paper.formation, 4, True)


def test_one_host_is_the_same_placement_on_loopback(paper: Scenario) -> None:
    n = len(paper.formation.order)
    p = one_host(paper.formation, list(range(20000, 20003 + n)), "peer", True)
    assert p.endpoint(access.LAUNCHER, False) == "tcp/127.0.0.1:20000"
    assert p.endpoint("leader", True) == "tls/127.0.0.1:20003"
    with pytest.raises(ValueError, match="expected"):
        one_host(paper.formation, [1, 2], "peer", True)


def test_ipv6_addresses_are_bracketed(paper: Scenario) -> None:
    data = {"hosts": {"a": {"address": "fd00::1", "vessels": [0, 1, 2, 3, 4]}}}
    assert parse_placement(data, paper.formation).endpoint("leader", True) == (
        "quic/[fd00::1]:7457?mixed_rel=1"
    )
    assert parse_placement(data | {"link": "tcp"}, paper.formation).endpoint(
        "leader", True) == "tls/[fd00::1]:7457"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"hosts": {}}, "at least one"),
        ({"hosts": {"a": {"address": "10.0.0.1", "vessels": [0, 1, 2, 3]}}}, "4 are on no host"),
        ({"hosts": {"a": {"address": "10.0.0.1", "vessels": [0, 1, 2, 3, 4, 9]}}},
         "vessel 9 is not in the scenario"),
        ({"hosts": {"a": {"address": "10.0.0.1", "vessels": [0, 1, 2, 3, 4]},
                    "b": {"address": "10.0.0.2", "vessels": [4]}}}, "already on host 'a'"),
        ({"hosts": {"a": {"address": "", "vessels": [0, 1, 2, 3, 4]}}}, "address"),
        ({"hosts": {"a": {"address": "10.0.0.1", "vessels": [0, 1, 2, 3, 4], "cpu": 2}}},
         "unknown field"),
        ({"coordinator": "zulu"}, "'zulu' is not a host"),
        ({"port": 65530}, "port: 65530 is outside"),
        ({"port": "7447"}, "expected an integer"),
        ({"zenoh": "mesh"}, "zenoh: expected one of"),
        ({"lease_ms": 10}, "lease_ms: 10 is outside"),
        ({"link": "udp"}, "link: expected one of quic, tcp"),
        ({"max_kbit_s": 0}, "max_kbit_s: expected a number in"),
        ({"max_kbit_s": "64"}, "max_kbit_s: expected a number in"),
        ({"max_kbit_s": True}, "max_kbit_s: expected a number in"),
        ({"speed": 1}, "unknown field"),
    ],
)
def test_a_bad_fleet_file_names_its_field(
    paper: Scenario, change: dict[str, Any], message: str
) -> None:
    with pytest.raises(PlacementError, match=message):
        parse_placement(TWO_HOSTS | change, paper.formation)


def test_each_host_gets_only_its_own_keys(tmp_path: Path, paper: Scenario) -> None:
    p = parse_placement(TWO_HOSTS, paper.formation)
    write_fleet(tmp_path / "k", paper.formation, "paper", placement=p)
    bravo = sorted(f.name for f in (tmp_path / "k" / "bravo").iterdir())
    assert bravo == sorted(
        ["ca.pem", *(f"vessel-{v}.{e}" for v in (2, 3, 4) for e in ("json5", "pem", "key"))]
    )
    creds = host_credentials(tmp_path / "k" / "bravo", p, "bravo", "paper")
    assert set(creds) == {"vessel-2", "vessel-3", "vessel-4"}
    config = json.loads(creds["vessel-3"].config.read_text())
    assert config["transport"]["link"]["tls"]["listen_private_key"] == str(
        (tmp_path / "k" / "bravo" / "vessel-3.key").absolute()
    )
    with pytest.raises(CredentialsError, match="not host 'alpha'"):
        host_credentials(tmp_path / "k" / "bravo", p, "alpha", "paper")
    with pytest.raises(CredentialsError, match="another fleet"):
        host_credentials(tmp_path / "k" / "bravo", p, "bravo", "other")


def test_a_certificate_is_valid_for_its_host_s_address(tmp_path: Path, paper: Scenario) -> None:
    from cryptography import x509

    p = parse_placement(TWO_HOSTS, paper.formation)
    write_fleet(tmp_path / "k", paper.formation, "paper", placement=p)
    cert = x509.load_pem_x509_certificate((tmp_path / "k" / "bravo" / "vessel-2.pem").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "10.0.0.2" in {str(a) for a in san.get_values_for_type(x509.IPAddress)}


def _fleet_file(tmp_path: Path, data: dict[str, Any] = TWO_HOSTS) -> Path:
    from flotilla.launch.inputs.toml_text import to_toml

    path = tmp_path / "fleet.toml"
    path.write_text(to_toml(data))
    return path


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--host", "alpha"], "--host places this host in a fleet file: give --hosts FILE"),
        (["--hosts", "FILE"], "name this machine with --host NAME (one of alpha, bravo)"),
        (["--hosts", "FILE", "--host", "zulu"], "--host zulu: not a host of"),
        (["--hosts", "FILE", "--host", "bravo"], "needs this host's credentials"),
        (["--hosts", "FILE", "--host", "bravo", "--zenoh", "router", "--insecure"],
         "every host must agree"),
        (["--hosts", "FILE", "--host", "bravo", "--keys", "nowhere"], "--keys nowhere: no such"),
        (["--hosts", "nofile.toml", "--host", "bravo"], "no such fleet file"),
        (["--hosts", "FILE", "--host", "bravo", "--insecure"],
         'says link = "quic", which is always TLS'),
    ],
)
def test_run_refuses_a_bad_placement_in_one_line(
    tmp_path: Path, flags: list[str], message: str
) -> None:
    fleet = str(_fleet_file(tmp_path))
    flags = [fleet if f == "FILE" else f for f in flags]
    r = flotilla("run", "paper", "--out", str(tmp_path / "out"), *flags, timeout=60)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.parametrize(
    ("where", "message"),
    [
        ("file", "fleet.toml: max_kbit_s: 5 kbit/s is below the 10.4 kbit/s"),
        ("flag", "--max-kbit-s: 5 kbit/s is below the 10.4 kbit/s"),
    ],
)
def test_a_budget_too_thin_for_the_state_stream_is_refused_in_one_line(
    tmp_path: Path, where: str, message: str
) -> None:
    """5 kbit/s cannot carry the 8 messages a second (4 per lost_after_s of 0.5 s) of 162 bytes
    on the air that keep a sender alive at its receivers."""
    budget = {"max_kbit_s": 5} if where == "file" else {}
    fleet = _fleet_file(tmp_path, TWO_HOSTS | budget | {"link": "tcp"})
    flag = ["--max-kbit-s", "5"] if where == "flag" else []
    r = flotilla("run", "paper", "--out", str(tmp_path / "out"), "--hosts", str(fleet),
                 "--host", "bravo", "--insecure", *flag, timeout=60)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_keys_per_host_prints_each_host_s_command(tmp_path: Path) -> None:
    fleet = _fleet_file(tmp_path)
    r = flotilla("keys", "paper", "--hosts", str(fleet), "--out", str(tmp_path / "k"))
    assert r.returncode == 0, r.stderr
    assert "--host bravo --keys" in r.stdout
    assert "vessel-3 quic/10.0.0.2:17013?mixed_rel=1" in r.stdout
    r = flotilla("keys", "paper", "--hosts", str(fleet), "--router", "--out", str(tmp_path / "j"))
    assert r.returncode == 2 and "the fleet file says it" in r.stderr


def test_the_lease_reaches_zenoh_s_config() -> None:
    from flotilla.agents.transport import KEEP_ALIVES, ZenohOptions, build_config

    config = build_config(ZenohOptions(lease_ms=2000))
    assert json.loads(config.get_json("transport/link/tx/lease")) == 2000
    assert json.loads(build_config(ZenohOptions()).get_json("transport/link/tx/lease")) == 10000
    # more keep-alives than Zenoh's 4 per lease: a lossy link must not lose them all
    assert json.loads(config.get_json("transport/link/tx/keep_alive")) == KEEP_ALIVES
    assert 0.5 ** KEEP_ALIVES < 1e-5
