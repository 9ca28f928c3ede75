"""Security of a fleet, tried as an attacker on the same machine would.

The policy (common.network.access) and the credentials (launch.security.credentials) on their
own, then real Zenoh sessions holding stolen or no credentials against sessions configured as
`flotilla run` configures its processes, then a whole realtime fleet under attack.
"""

from __future__ import annotations

import json
import re
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.x509.oid import NameOID

from flotilla.agents import transport
from flotilla.common.network import access
from flotilla.common.network.placement import QUIC_METADATA
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire import keys
from flotilla.common.wire.compact import decode_compact, encode_compact
from flotilla.common.wire.messages import encode_float
from flotilla.launch.security.credentials import CA_FILE, write_fleet

FLEET = "f"


# -- the policy ------------------------------------------------------------------------------


def _by_subject(paper: Scenario, **kw: Any) -> dict[str, access.Grant]:
    return {g.subject: g for g in access.grants(paper.formation, FLEET, **kw)}


def test_a_vessel_publishes_only_its_own_keys_and_hears_only_its_in_neighbours(
    paper: Scenario,
) -> None:
    g = _by_subject(paper)
    assert set(g) == {"leader", "vessel-1", "vessel-2", "vessel-3", "vessel-4", "launcher",
                      "observer", "operator"}  # the operator: tests/test_operator_channel.py
    v4 = g["vessel-4"]  # in-neighbours 2 and 3, no out-neighbour
    assert v4.put == ("flotilla/f/4/state", "flotilla/f/4/telemetry", "flotilla/f/4/progress",
                      "flotilla/f/4/hears/2", "flotilla/f/4/hears/3", "flotilla/f/4/clock")
    assert v4.token == ("flotilla/f/4/alive",)
    assert v4.subscribe == ("flotilla/f/2/state", "flotilla/f/3/state", "flotilla/f/start",
                            "flotilla/f/4/clock_reply", "flotilla/f/mission/accepted")
    v2 = g["vessel-2"]  # hears 1, heard by 4: it reads 4's progress (lockstep flow control)
    assert v2.subscribe == ("flotilla/f/1/state", "flotilla/f/4/hears/2", "flotilla/f/4/progress",
                            "flotilla/f/start", "flotilla/f/2/clock_reply",
                            "flotilla/f/mission/accepted")
    # only the launcher puts the start time; the observer puts nothing at all
    assert [s for s, x in g.items() if keys.start_key(FLEET) in x.put] == ["launcher"]
    assert g["observer"].put == () and g["observer"].token == ("flotilla/f/observer",)
    assert g["observer"].query == ("flotilla/f/mission/state",)  # never mission/command
    assert "observer" not in _by_subject(paper, observed=False)


def test_the_access_control_denies_by_default_and_every_rule_names_a_subject(
    paper: Scenario,
) -> None:
    acl = access.access_control(access.grants(paper.formation, FLEET))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert all(r["permission"] == "allow" and r["key_exprs"] for r in rules.values())
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]}["vessel-3"] == ["vessel-3"]
    used = [rid for p in acl["policies"] for rid in p["rules"]]
    assert sorted(used) == sorted(rules)  # every rule belongs to exactly one subject's policy
    # what vessel 3 may send in: its own keys, nothing else
    v3_in = rules["vessel-3/in-put"]
    assert v3_in["flows"] == ["ingress"] and v3_in["messages"] == ["put"]
    assert v3_in["key_exprs"] == [keys.state_key(FLEET, 3), keys.telemetry_key(FLEET, 3),
                                  keys.progress_key(FLEET, 3), keys.hears_key(FLEET, 3, 0),
                                  keys.clock_key(FLEET, 3)]
    # the launcher's wildcard subscription may be asked of vessel 3 (Zenoh compares by
    # inclusion, and flotilla/f/*/progress is not included in flotilla/f/3/progress)
    assert keys.progress_key(FLEET, "*") in rules["vessel-3/out-sub"]["key_exprs"]
    assert keys.telemetry_key(FLEET, "*") in rules["vessel-3/out-sub"]["key_exprs"]


def test_a_vessel_s_access_control_names_only_the_processes_it_links_to(
    paper: Scenario,
) -> None:
    fleet_grants = access.grants(paper.formation, FLEET)
    names = {g.subject for g in access.linked(paper.formation, fleet_grants, "vessel-1")}
    assert names == {"leader", "vessel-2", "launcher", "observer"}  # Ω1 = {0}, 2 hears 1
    acl = access.access_control(fleet_grants, access.linked(paper.formation, fleet_grants,
                                                            "vessel-1"))
    assert "vessel-3" not in {s["id"] for s in acl["subjects"]}  # vessel 3 gets the default
    assert len(access.linked(paper.formation, fleet_grants, "observer")) == len(fleet_grants)


def test_intersects() -> None:
    assert access.intersects("a/*/state", "a/3/state")
    assert access.intersects("a/3/state", "a/3/state")
    assert not access.intersects("a/*/state", "a/3/progress")
    assert not access.intersects("a/*", "a/3/state")


def test_a_router_relays_what_the_fleet_sends(paper: Scenario) -> None:
    g = _by_subject(paper, router=True)
    assert set(g["router"].put) == {e for s, x in g.items() if s != "router" for e in x.put}


def test_only_the_launcher_answers_a_vessel_s_clock_and_only_to_it(paper: Scenario) -> None:
    """common.network.clock: a vessel puts its own clock requests and hears only the replies
    to it; the launcher alone puts replies, one key per vessel of the graph, and hears every
    request. No one else may do either."""
    g = _by_subject(paper)
    replies = {keys.clock_reply_key(FLEET, v) for v in paper.formation.order}
    for v in paper.formation.order:
        x = g[access.subject(v)]
        assert [k for k in x.put if k.endswith("/clock")] == [keys.clock_key(FLEET, v)]
        assert [k for k in x.subscribe if "clock" in k] == [keys.clock_reply_key(FLEET, v)]
        assert not replies & set(x.put)
    assert set(g["launcher"].put) == {keys.start_key(FLEET), *replies}
    assert keys.clock_key(FLEET, "*") in g["launcher"].subscribe
    assert not any("clock" in k for k in (*g["observer"].put, *g["observer"].subscribe))
    # vessel 1's ingress takes a reply on its key from the launcher and from no one else
    acl = access.access_control(access.grants(paper.formation, FLEET),
                                access.linked(paper.formation,
                                              access.grants(paper.formation, FLEET), "vessel-1"))
    takes = {r["id"].split("/")[0] for r in acl["rules"] if r["flows"] == ["ingress"]
             and "put" in r["messages"] and any(access.intersects(e, keys.clock_reply_key(
                 FLEET, 1)) for e in r["key_exprs"])}
    assert takes == {"launcher"}, takes


# -- the credentials -------------------------------------------------------------------------


def test_secrets_are_readable_by_the_owner_only(tmp_path: Path, paper: Scenario) -> None:
    d = tmp_path / "secrets"
    creds = write_fleet(d, paper.formation, FLEET)
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    for name, c in creds.items():
        assert stat.S_IMODE((d / f"{name}.key").stat().st_mode) == 0o600
        assert stat.S_IMODE(c.config.stat().st_mode) == 0o600
        text = c.config.read_text()
        assert "PRIVATE KEY" not in text  # the config names the key file, never holds it
        doc = json.loads(text)
        assert doc["transport"]["link"]["protocols"] == ["tls", "quic"]  # no tcp/, no udp/
        assert doc["transport"]["link"]["tls"]["enable_mtls"] is True
    with pytest.raises(FileExistsError):  # never written over
        write_fleet(d, paper.formation, FLEET)


def test_each_certificate_names_its_process_and_is_signed_by_the_run_s_ca(
    tmp_path: Path, paper: Scenario
) -> None:
    d = tmp_path / "secrets"
    write_fleet(d, paper.formation, FLEET, hosts={"vessel-2": "10.0.0.2"})
    ca = x509.load_pem_x509_certificate((d / CA_FILE).read_bytes())
    cert = x509.load_pem_x509_certificate((d / "vessel-2.pem").read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "vessel-2"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "10.0.0.2" in {str(ip) for ip in san.get_values_for_type(x509.IPAddress)}
    cert.verify_directly_issued_by(ca)  # raises if not
    other = tmp_path / "other"
    write_fleet(other, paper.formation, FLEET)
    other_ca = x509.load_pem_x509_certificate((other / CA_FILE).read_bytes())
    with pytest.raises((InvalidSignature, ValueError)):
        cert.verify_directly_issued_by(other_ca)


# -- sessions --------------------------------------------------------------------------------

Sessions = Callable[..., Any]


@pytest.fixture
def sessions() -> Iterator[Sessions]:
    opened: list[Any] = []

    def open_(config: Path | None, mode: str = "peer", listen: tuple[str, ...] = (),
              connect: tuple[str, ...] = ()) -> Any:
        s = transport.open_session(transport.ZenohOptions(mode, listen, connect, config))
        opened.append(s)
        return s

    yield open_
    for s in reversed(opened):
        s.close()


def _edited(config: Path, out: Path, edit: Callable[[dict[str, Any]], None]) -> Path:
    doc = json.loads(config.read_text())
    edit(doc)
    out.write_text(json.dumps(doc))
    return out


def _wait_for(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


@pytest.fixture(params=["tls", "quic"])
def victim(
    request: pytest.FixtureRequest, tmp_path: Path, paper: Scenario, sessions: Sessions
) -> dict[str, Any]:
    """Vessel 1 as `flotilla run` configures it, listening on TLS over TCP (loopback's link) or
    QUIC (a fleet file's), subscribed like a follower (its in-neighbour's state, the start key);
    what reaches it is in ``got``."""
    creds = write_fleet(tmp_path / "secrets", paper.formation, FLEET)
    port = transport.free_tcp_port()
    endpoint = (transport.loopback_endpoint(port, tls=True) if request.param == "tls"
                else f"quic/127.0.0.1:{port}{QUIC_METADATA}")
    v1 = sessions(creds["vessel-1"].config, listen=(endpoint,))
    got: list[tuple[str, bytes]] = []
    for key in (keys.state_key(FLEET, 0), keys.state_key(FLEET, 1), keys.start_key(FLEET)):
        transport.subscribe(v1, key, lambda k, p: got.append((k, p)))
    return {"creds": creds, "endpoint": endpoint, "session": v1, "got": got,
            "dir": tmp_path / "secrets"}


def test_without_credentials_nothing_connects(
    tmp_path: Path, paper: Scenario, victim: dict[str, Any], sessions: Sessions,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Each refused client waits out its connect timeout: 1 s here, not the 5 s a fleet's
    client waits (the fleet's own certificate connects in some 25 ms on loopback, measured;
    the control below keeps the 5 s)."""
    monkeypatch.setattr(transport, "CLIENT_CONNECT_TIMEOUT_MS", 1000)
    tls_port = victim["endpoint"]
    # plain TCP to a TLS listener; plain UDP to a QUIC one
    plain = re.sub(r"^tls/", "tcp/", re.sub(r"^quic/(.*)\?.*$", r"udp/\1", tls_port))
    assert plain.startswith(("tcp/", "udp/"))
    with pytest.raises(transport.TransportError, match="Unable to connect"):
        sessions(None, mode="client", connect=(plain,))
    # TLS that trusts the fleet's CA but shows no certificate of its own
    no_cert = tmp_path / "no-cert.json5"
    no_cert.write_text(json.dumps({"transport": {"link": {"tls": {
        "root_ca_certificate": str(victim["dir"] / CA_FILE)}}}}))
    with pytest.raises(transport.TransportError, match="Unable to connect"):
        sessions(no_cert, mode="client", connect=(tls_port,))
    # a well-formed certificate named vessel-1, from another CA (another run's, or forged)
    other = write_fleet(tmp_path / "other", paper.formation, FLEET)
    with pytest.raises(transport.TransportError, match="Unable to connect"):
        sessions(other["leader"].config, mode="client", connect=(tls_port,))
    # the control: the fleet's own leader certificate connects
    monkeypatch.undo()
    sessions(victim["creds"]["leader"].config, mode="client", connect=(tls_port,))
    assert victim["got"] == []


def _publish_until_heard(session: Any, key: str, payload: bytes, got: list[Any]) -> bool:
    """Put ``payload`` on ``key`` until it shows in ``got`` (the link may still be coming up)."""
    pub = session.declare_publisher(key)
    deadline = time.monotonic() + 10.0
    while not any(k == key for k, _ in got):
        if time.monotonic() > deadline:
            return False
        pub.put(payload)
        time.sleep(0.02)
    return True


def test_stolen_vessel_3_credentials_cannot_speak_for_vessel_1_the_leader_or_the_launcher(
    tmp_path: Path, victim: dict[str, Any], sessions: Sessions
) -> None:
    """The thief's own config is its own business: it turns its access control off. The
    victim's config alone must stop it."""
    got, ep, creds = victim["got"], victim["endpoint"], victim["creds"]
    thief_config = _edited(creds["vessel-3"].config, tmp_path / "thief.json5",
                           lambda d: d.pop("access_control"))
    thief = sessions(thief_config, connect=(ep,))
    assert _wait_for(lambda: len(list(victim["session"].info.peers_zid())) == 1)
    for key in (keys.state_key(FLEET, 0), keys.state_key(FLEET, 1), keys.start_key(FLEET)):
        pub = thief.declare_publisher(key)
        for _ in range(50):
            pub.put(encode_float(1e300))
            time.sleep(0.01)
    # the control, on the same victim: the real leader's and launcher's puts do arrive
    leader = sessions(creds["leader"].config, connect=(ep,))
    assert _publish_until_heard(leader, keys.state_key(FLEET, 0), b"leader", got)
    launcher = sessions(creds["launcher"].config, connect=(ep,))
    assert _publish_until_heard(launcher, keys.start_key(FLEET), b"start", got)
    assert {p for _, p in got} == {b"leader", b"start"}, got


def test_no_vessel_can_answer_another_s_clock(
    tmp_path: Path, victim: dict[str, Any], sessions: Sessions
) -> None:
    """Vessel 1's clock replies come from the launcher alone: vessel 3 (not linked to it) and
    vessel 2 (its out-neighbour, linked), their own access control off, put forged replies on
    vessel 1's reply key, and vessel 1 never hears them; the launcher's does arrive."""
    got, ep, creds = victim["got"], victim["endpoint"], victim["creds"]
    key = keys.clock_reply_key(FLEET, 1)
    transport.subscribe(victim["session"], key, lambda k, p: got.append((k, p)))
    for who in ("vessel-3", "vessel-2"):
        config = _edited(creds[who].config, tmp_path / f"{who}.json5",
                         lambda d: d.pop("access_control"))
        thief = sessions(config, connect=(ep,))
        pub = thief.declare_publisher(key)
        for _ in range(50):
            pub.put(b"forged")
            time.sleep(0.01)
    launcher = sessions(creds["launcher"].config, connect=(ep,))
    assert _publish_until_heard(launcher, key, b"reply", got)
    assert {p for k, p in got if k == key} == {b"reply"}, got


def test_the_victim_drops_a_thief_s_puts_even_when_it_tells_the_thief_what_it_wants(
    tmp_path: Path, paper: Scenario, sessions: Sessions
) -> None:
    """A compromised neighbour, and ingress alone: vessel 2 (which vessel 1 links to, as its
    out-neighbour) puts on the leader's key. The victim's egress rules are opened so that the
    thief learns the victim's subscriptions (its publisher matches and it sends); the victim's
    ingress rules drop every sample."""
    creds = write_fleet(tmp_path / "secrets", paper.formation, FLEET)

    def open_egress(doc: dict[str, Any]) -> None:
        acl = doc["access_control"]
        acl["rules"].append({"id": "all-out", "messages": ["put", "declare_subscriber"],
                             "flows": ["egress"], "permission": "allow", "key_exprs": ["**"]})
        for p in acl["policies"]:
            p["rules"].append("all-out")

    endpoint = transport.loopback_endpoint(transport.free_tcp_port(), tls=True)
    v1 = sessions(_edited(creds["vessel-1"].config, tmp_path / "v1.json5", open_egress),
                  listen=(endpoint,))
    got: list[tuple[str, bytes]] = []
    transport.subscribe(v1, keys.state_key(FLEET, 0), lambda k, p: got.append((k, p)))
    thief = sessions(_edited(creds["vessel-2"].config, tmp_path / "thief.json5",
                             lambda d: d.pop("access_control")), connect=(endpoint,))
    pub = transport.declare_state_publisher(thief, keys.state_key(FLEET, 0))
    assert _wait_for(lambda: transport.has_subscribers(pub))  # it knows, and it sends
    for _ in range(100):
        pub.put(b"fake leader")
        time.sleep(0.005)
    leader = sessions(creds["leader"].config, connect=(endpoint,))
    assert _publish_until_heard(leader, keys.state_key(FLEET, 0), b"leader", got)
    assert {p for _, p in got} == {b"leader"}


def test_a_follower_may_tell_its_own_presence_and_no_one_else_s(
    tmp_path: Path, paper: Scenario, sessions: Sessions
) -> None:
    """Where the vessels sense each other, every follower links to every other: vessel 3, no
    neighbour of vessel 1's in the graph, may tell vessel 1 its own presence, and only that.
    With its stolen credentials (its own access control off), it puts vessel 2's and vessel
    4's presence too, and a leader's, which has none: vessel 1's ingress rules drop them all."""
    creds = write_fleet(tmp_path / "secrets", paper.formation, FLEET, presence=True)
    endpoint = transport.loopback_endpoint(transport.free_tcp_port(), tls=True)
    v1 = sessions(creds["vessel-1"].config, listen=(endpoint,))
    got: list[tuple[str, bytes]] = []
    transport.subscribe(v1, keys.presence_key(FLEET, "*"), lambda k, p: got.append((k, p)))
    thief = sessions(_edited(creds["vessel-3"].config, tmp_path / "thief.json5",
                             lambda d: d.pop("access_control")), connect=(endpoint,))
    assert _wait_for(lambda: len(list(v1.info.peers_zid())) == 1)
    for v in (0, 2, 4):
        pub = transport.declare_presence_publisher(thief, keys.presence_key(FLEET, v))
        for _ in range(50):
            pub.put(b"forged presence")
            time.sleep(0.005)
    assert _publish_until_heard(thief, keys.presence_key(FLEET, 3), b"vessel 3", got)
    # the control: vessel 2 tells its own
    v2 = sessions(creds["vessel-2"].config, connect=(endpoint,))
    assert _publish_until_heard(v2, keys.presence_key(FLEET, 2), b"vessel 2", got)
    assert {p for _, p in got} == {b"vessel 3", b"vessel 2"}, got


# -- a fleet under attack --------------------------------------------------------------------


def _cmdline(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")


@pytest.mark.serial
@pytest.mark.slow
def test_a_realtime_fleet_ignores_a_spoofed_leader_and_a_fake_start(tmp_path: Path) -> None:
    """The attack of issue 10, with vessel 3's credentials stolen from the run directory: the
    thief reads the endpoints off the processes' command lines, sends a start time of 1e300 to
    every vessel, and republishes the leader's messages 20 m off with a larger step, as the
    leader's to vessel 1 and as vessel 1's to vessel 2.
    The fleet converges as if nothing happened, and no such message reached a vessel."""
    import subprocess
    import sys

    from flotilla.agents.vessel_log import read_stats
    from tests.cli_helpers import ROOT, variant

    out = tmp_path / "run"
    # 20 s: the fleet settles by 11 s, and every step under attack counts alike
    scenario = variant(tmp_path, "paper", duration=20.0)
    run = subprocess.Popen(
        [sys.executable, "-m", "flotilla.launch",
         "run", str(scenario), "--clock", "realtime", "--out",
         str(out), "--quiet", "--viewer", "none", "--no-recording", "--fleet", "attacked"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    thief: Any = None
    sent = {"start": 0, "spoof": 0}
    try:
        pids = out / "processes.json"
        assert _wait_for(lambda: pids.exists() and "vessel-4" in pids.read_text(), 60)
        procs = json.loads(pids.read_text())
        endpoints = {}
        for name in ("leader", "vessel-1", "vessel-2", "vessel-4"):
            argv = _cmdline(procs[name])
            endpoints[name] = argv[argv.index("--listen") + 1]
            assert "PRIVATE KEY" not in " ".join(argv)  # no secret on a command line
        stolen = out / ".secrets" / "vessel-3.json5"
        config = _edited(stolen, tmp_path / "thief.json5", lambda d: d.pop("access_control"))
        thief = transport.open_session(
            transport.ZenohOptions("peer", (), tuple(endpoints.values()), config)
        )
        start = thief.declare_publisher(keys.start_key("attacked"))
        spoof = thief.declare_publisher(keys.state_key("attacked", 0))
        spoof_1 = thief.declare_publisher(keys.state_key("attacked", 1))  # to vessel 2

        # vessel 3 may hear the leader: the thief's honest subscription feeds its lies
        heard = transport.subscribe_latest(thief, keys.state_key("attacked", 0), 64)
        while run.poll() is None:
            start.put(encode_float(1e300))
            sent["start"] += 1
            for payload in transport.take_payloads(heard):
                m, period, seq = decode_compact(payload, 0.01)
                x, y, psi = m.pose
                fake = m._replace(step=m.step + 1000, pose=(x + 20.0, y, psi))
                spoof.put(encode_compact(fake, period, seq + 1))
                spoof_1.put(encode_compact(fake._replace(vessel=1), period, seq + 1))
                sent["spoof"] += 1
            time.sleep(0.01)
        stdout, stderr = run.communicate()
    finally:
        if thief is not None:
            thief.close()
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, stdout + stderr
    assert sent["start"] > 100 and sent["spoof"] > 1000, sent  # the attack did run
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["secure"] and doc["converged"] and doc["final_error_m"] < 0.05
    assert doc["edges"]["1<-0"]["final_error_m"] < 0.05
    assert doc["edges"]["2<-1"]["final_error_m"] < 0.05
    for v in (1, 2, 3, 4):
        stats = read_stats(out, v)
        assert stats is not None and stats["bad_messages"] == 0, (v, stats)
    assert not (out / ".secrets").exists()  # the run's keys went with it


@pytest.mark.slow
def test_a_fleet_started_by_hand_with_flotilla_keys(tmp_path: Path) -> None:
    """`flotilla keys`, then a leader and a follower started by hand on TLS endpoints with
    their configs: they run as `simulate` does, and neither warns that it is insecure."""
    import subprocess
    import sys

    from flotilla.agents.vessel_log import read_log
    from flotilla.common.scenario.parse import parse_scenario
    from flotilla.common.simulation.fleet import simulate
    from tests.cli_helpers import ROOT, flotilla, to_toml
    from tests.conftest import scenario_data

    data = scenario_data("paper") | {"duration": 2.0}
    data["follower"] = [data["follower"][0]]
    path = tmp_path / "pair.toml"
    path.write_text(to_toml(data))
    secrets = tmp_path / "keys"
    r = flotilla("keys", str(path), "--out", str(secrets), "--fleet", "byhand", "--no-observer")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in secrets.glob("*.json5")) == [
        "launcher.json5", "leader.json5", "operator.json5", "vessel-1.json5"
    ]  # the operator's: every fleet has one (docs/operations.md)
    lp, fp = transport.free_tcp_ports(2)
    common = [str(path), "--out", str(tmp_path), "--fleet", "byhand"]

    def start(*argv: str) -> subprocess.Popen[str]:
        return subprocess.Popen([sys.executable, "-m", "flotilla.launch", *argv, *common], cwd=ROOT,
                                stderr=subprocess.PIPE, text=True)

    procs = [
        start("vessel", "--id", "1", "--config", str(secrets / "vessel-1.json5"),
              "--listen", f"tls/127.0.0.1:{fp}", "--connect", f"tls/127.0.0.1:{lp}"),
        start("leader", "--config", str(secrets / "leader.json5"),
              "--listen", f"tls/127.0.0.1:{lp}"),
    ]
    try:
        errs = [p.communicate(timeout=60)[1] for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, err in zip(procs, errs, strict=True):
        assert p.returncode == 0, err
        assert "no --config" not in err
    got = sorted(read_log(tmp_path, 0) + read_log(tmp_path, 1), key=lambda m: (m.step, m.vessel))
    ref = simulate(parse_scenario(data, "pair"))
    assert [(m.step, m.vessel, m.pose, m.nu) for m in got] == [
        (m.step, m.vessel, m.pose, m.nu) for m in ref
    ]


def test_keys_refuses_bad_input_in_one_line(tmp_path: Path) -> None:
    from tests.cli_helpers import flotilla

    (tmp_path / "exists").mkdir()
    for argv, message in (
        (["--out", str(tmp_path / "exists")], "exists (credentials are never written over)"),
        (["--out", str(tmp_path / "k"), "--host", "vessel-9=10.0.0.9"], "no process 'vessel-9'"),
        (["--out", str(tmp_path / "k"), "--host", "leader"], "expected NAME=ADDR"),
        (["--out", str(tmp_path / "k"), "--fleet", "a/b"], "fleet name 'a/b'"),
    ):
        r = flotilla("keys", "paper", *argv)
        assert r.returncode == 2 and message in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "k").exists()


@pytest.mark.slow
def test_insecure_says_so_and_the_default_is_secure(tmp_path: Path) -> None:
    from tests.cli_helpers import flotilla

    r = flotilla("run", "paper", "--insecure", "--quiet", "--no-recording", "--out",
                 str(tmp_path / "insecure"))
    assert r.returncode == 0, r.stderr
    assert r.stderr.startswith("flotilla run: WARNING: --insecure: plain TCP")
    assert json.loads((tmp_path / "insecure" / "metrics.json").read_text())["secure"] is False
    r = flotilla("run", "paper", "--quiet", "--no-recording", "--out", str(tmp_path / "secure"))
    assert r.returncode == 0, r.stderr
    assert "WARNING" not in r.stderr and "no --config" not in r.stderr
    assert json.loads((tmp_path / "secure" / "metrics.json").read_text())["secure"] is True
    # the keys went with the run
    assert not (tmp_path / "secure" / ".secrets").exists()
