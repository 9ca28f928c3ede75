"""The operator channel's plumbing (issue 22): its messages, its access control, the leader's
server shell with a fake decide(), and `flotilla command`'s answers and exit codes.

Zenoh sessions are on loopback, on TLS, with credentials as `flotilla run` makes them; the
leader's step loop is a thread that calls serve() as the real loop would between steps.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest

from flotilla.agents import transport
from flotilla.common.mission.commands import (
    Abort,
    Command,
    Formation,
    GoTo,
    Hold,
    Record,
    Speed,
    Waypoints,
    parse_records,
)
from flotilla.common.mission.plan import Refused
from flotilla.common.mission.state import decode_state
from flotilla.common.mission.wire import (
    Announcement,
    Answer,
    Request,
    decode_announcement,
    decode_answer,
    decode_request,
    encode_announcement,
    encode_answer,
    encode_request,
    refused,
)
from flotilla.common.network import access
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.wire import keys
from flotilla.common.wire.messages import SCHEMA_VERSION, MessageError
from flotilla.launch.cli import main
from flotilla.launch.operator import Connection, NoAnswer, Operator, describe, write_connection
from flotilla.launch.security.credentials import Credentials, write_fleet
from flotilla.leader import operator_channel
from flotilla.leader.operator_channel import COMMANDS_JSONL, OperatorChannel, recorded_state

FLEET = "f"


# -- the wire --------------------------------------------------------------------------------


@pytest.mark.parametrize("command", [
    Speed(0.5), GoTo(10.0, -4.5), Hold(), Abort(),
    Waypoints(((0.0, 0.0), (30.0, 5.0)), append=True, speed=1.5),
    Formation({1: (-5.0, 5.0), 3: (-10.0, 0.0)}, 20.0),
])
def test_requests_and_announcements_round_trip(command: Command) -> None:
    r = Request(2**63 - 1, "ann", command)
    assert decode_request(encode_request(r)) == r
    a = Announcement(3, Record(120, 1.2, command, 1.5))
    assert decode_announcement(encode_announcement(a)) == a


def test_answers_round_trip() -> None:
    for a in (Answer(7, 120, 1.2), refused(7, "the leader is already\n holding")):
        assert decode_answer(encode_answer(a)) == a
    assert refused(7, "a\n b").reason == "a b"  # one line


def _packed(*fields: Any) -> bytes:
    return msgpack.packb([SCHEMA_VERSION, *fields])


@pytest.mark.parametrize(("payload", "problem"), [
    (b"\xc1", "not msgpack"),
    (msgpack.packb([SCHEMA_VERSION + 1, 1, "ann", {"kind": "hold"}]), "schema version"),
    (_packed(1, "ann"), "expected an array of 4"),
    (_packed(-1, "ann", {"kind": "hold"}), "request_id"),
    (_packed(2**64 - 1, "ann", {"kind": "hold"}), "request_id"),
    (_packed(1, "", {"kind": "hold"}), "operator"),
    (_packed(1, "a\nb", {"kind": "hold"}), "operator"),
    (_packed(1, "ann", {"kind": "speed", "speed": 0}), "command.speed: 0 is out of range"),
    (_packed(1, "ann", {"kind": "hold", "extra": 1}), "command"),
    (_packed(1, "ann", {"kind": "teleport"}), "command.kind"),
    (_packed(1, "ann", [1, 2]), "command"),
])
def test_a_bad_request_is_refused_with_the_field_at_fault(payload: bytes, problem: str) -> None:
    with pytest.raises(MessageError, match=problem):
        decode_request(payload)


@pytest.mark.parametrize(("payload", "problem"), [
    (_packed(1, 5, None, None), "at_s"),
    (_packed(1, 5, float("nan"), None), "at_s"),
    (_packed(1, 5, 1.0, "but refused"), "no step"),
    (_packed(1, None, None, ""), "reason"),
    (_packed(1, -5, 1.0, None), "step"),
])
def test_a_bad_answer_is_named(payload: bytes, problem: str) -> None:
    with pytest.raises(MessageError, match=problem):
        decode_answer(payload)


def test_a_bad_announcement_is_named() -> None:
    with pytest.raises(MessageError, match=r"record\.step"):
        decode_announcement(_packed(0, {"step": -1, "at_s": 0.0, "command": {"kind": "hold"}}))
    with pytest.raises(MessageError, match="index"):
        decode_announcement(_packed(-1, {"step": 1, "at_s": 0.0, "command": {"kind": "hold"}}))


# -- access control --------------------------------------------------------------------------


def _grants(paper: Scenario, **kw: Any) -> dict[str, access.Grant]:
    return {g.subject: g for g in access.grants(paper.formation, FLEET, **kw)}


def test_the_operator_alone_may_command_and_the_leader_alone_answer(paper: Scenario) -> None:
    g = _grants(paper, router=True)
    command, accepted = keys.command_key(FLEET), keys.accepted_key(FLEET)
    state = keys.mission_state_key(FLEET)
    askers = {s for s, x in g.items() if command in x.query}
    assert askers == {"operator", "router"}  # the router relays what the operator may ask
    assert g["operator"] == access.Grant("operator", query=(command,))
    assert {s for s, x in g.items() if command in x.queryable} == {"leader", "router"}
    assert g["leader"].queryable == (command, state)
    assert {s for s, x in g.items() if accepted in x.put} == {"leader", "router"}
    for v in paper.formation.followers:
        x = g[access.subject(v)]
        assert accepted in x.subscribe and x.query == (state,) and x.queryable == ()
    # the observer may ask for the mission state (observer.process), never command
    assert g["observer"].query == (state,) and accepted in g["observer"].subscribe
    assert g["observer"].queryable == () and accepted not in g["observer"].put
    assert g["launcher"].query == g["launcher"].queryable == ()


def test_the_leader_takes_command_queries_from_the_operator_only(paper: Scenario) -> None:
    fleet_grants = access.grants(paper.formation, FLEET)
    acl = access.access_control(fleet_grants, access.linked(paper.formation, fleet_grants,
                                                            "leader"))
    takes = {r["id"].split("/")[0] for r in acl["rules"] if r["flows"] == ["ingress"]
             and "query" in r["messages"] and keys.command_key(FLEET) in r["key_exprs"]}
    assert takes == {"operator"}
    replies_to = {r["id"].split("/")[0] for r in acl["rules"] if r["flows"] == ["egress"]
                  and "reply" in r["messages"] and keys.command_key(FLEET) in r["key_exprs"]}
    assert replies_to == {"operator"}


# -- the server, on real sessions ------------------------------------------------------------


class FakeLeader:
    """The leader's session with an OperatorChannel, served by a thread standing in for its
    step loop; decide() accepts a speed below 1 at step 100 and refuses everything else."""

    def __init__(self, creds: dict[str, Credentials], run_dir: Path) -> None:
        self.endpoint = transport.loopback_endpoint(transport.free_tcp_port(), tls=True)
        self.session = transport.open_session(transport.ZenohOptions(
            "peer", (self.endpoint,), (), creds["leader"].config))
        self.decided: list[Command] = []
        self.channel = OperatorChannel(self.session, FLEET, self.decide, run_dir)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def decide(self, command: Command) -> Record | Refused:
        self.decided.append(command)
        if isinstance(command, Speed) and command.speed < 1.0:
            return Record(100 + len(self.decided), 1.0, command)
        return Refused("not this one")

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.channel.serve()
            time.sleep(0.01)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.channel.close()
        self.session.close()


@pytest.fixture
def fleet(tmp_path: Path, paper: Scenario) -> Iterator[tuple[FakeLeader, dict[str, Credentials]]]:
    creds = write_fleet(tmp_path / "secrets", paper.formation, FLEET)
    leader = FakeLeader(creds, tmp_path)
    yield leader, creds
    leader.close()


def _operator(leader: FakeLeader, config: Path | None, timeout_s: float = 5.0) -> Operator:
    return Operator(Connection(FLEET, (leader.endpoint,), config), "ann", timeout_s)


def test_commands_get_answers_and_accepted_ones_are_recorded_and_announced(
    fleet: tuple[FakeLeader, dict[str, Credentials]], tmp_path: Path
) -> None:
    leader, creds = fleet
    follower = transport.open_session(transport.ZenohOptions(
        "peer", (), (leader.endpoint,), creds["vessel-1"].config))
    heard: list[bytes] = []
    transport.subscribe(follower, keys.accepted_key(FLEET), lambda k, p: heard.append(p))
    try:
        time.sleep(0.5)  # the follower's subscription reaches the leader
        with _operator(leader, creds["operator"].config) as op:
            yes = op.send(Speed(0.5))
            no = op.send(Speed(3.0))
        assert yes.accepted and (yes.step, yes.at_s) == (101, 1.0)
        assert describe(Speed(0.5), yes) == "accepted: speed takes effect at step 101 (t = 1.00 s)"
        assert describe(Speed(3.0), no) == "refused: speed: not this one"
        records = parse_records((tmp_path / COMMANDS_JSONL).read_text())
        assert records == (Record(101, 1.0, Speed(0.5)),)  # the refusal is not recorded
        assert recorded_state(tmp_path).records == records
        deadline = time.monotonic() + 5.0
        while not heard and time.monotonic() < deadline:
            time.sleep(0.02)
        assert [decode_announcement(p) for p in heard] == [Announcement(0, records[0])]
        # a follower that comes back asks for the state
        replies = list(follower.get(keys.mission_state_key(FLEET), timeout=5.0))
        assert [decode_state(r.ok.payload.to_bytes()).records for r in replies
                if r.ok is not None] == [records]
    finally:
        follower.close()


def test_no_one_but_the_operator_may_command(
    fleet: tuple[FakeLeader, dict[str, Credentials]], tmp_path: Path
) -> None:
    """No credentials at all (the TLS handshake fails: no session), a vessel's, the
    observer's and the launcher's certificates, the vessel's with its own access control off
    (no answer): the leader's decide() never sees the command."""
    leader, creds = fleet
    doc = json.loads(creds["vessel-3"].config.read_text())
    doc.pop("access_control")
    thief = tmp_path / "thief.json5"
    thief.write_text(json.dumps(doc))
    with (pytest.raises(transport.TransportError, match="cannot open Zenoh session"),
          _operator(leader, None, timeout_s=1.5) as op):
        op.send(Speed(0.5))
    for config in (thief, creds["observer"].config, creds["launcher"].config):
        with _operator(leader, config, timeout_s=1.5) as op, pytest.raises(NoAnswer):
            op.send(Speed(0.5))
    assert leader.decided == []
    with _operator(leader, creds["operator"].config) as op:  # the control
        assert op.send(Speed(0.5)).accepted
    assert leader.decided == [Speed(0.5)]


def test_the_observer_s_state_query_is_answered_and_it_still_cannot_command(
    fleet: tuple[FakeLeader, dict[str, Credentials]]
) -> None:
    """The observer's StateAsk, on the observer's certificate, has the leader's mission state
    (its start, or a gap: observer.process); with the same certificate a command is dropped."""
    from flotilla.observer.process import StateAsk

    leader, creds = fleet
    with _operator(leader, creds["operator"].config) as op:
        assert op.send(Speed(0.5)).accepted
    observer = transport.open_session(transport.ZenohOptions(
        "peer", (), (leader.endpoint,), creds["observer"].config))
    try:
        replies: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        ask = StateAsk(observer, FLEET, replies)
        deadline = time.monotonic() + 10.0
        while not ask.answered and time.monotonic() < deadline:
            ask.tick(wanted=False)  # again every ASK_EVERY_S until the leader answers
            time.sleep(0.05)
        assert ask.answered
        assert decode_state(replies.get(timeout=1.0).decode()).records == (
            Record(101, 1.0, Speed(0.5)),)
    finally:
        observer.close()
    with _operator(leader, creds["observer"].config, timeout_s=1.5) as op, \
            pytest.raises(NoAnswer):
        op.send(Speed(0.6))
    assert leader.decided == [Speed(0.5)]


def test_a_retried_request_is_answered_again_and_decided_once(
    fleet: tuple[FakeLeader, dict[str, Credentials]]
) -> None:
    leader, creds = fleet
    with _operator(leader, creds["operator"].config) as op:
        payload = encode_request(Request(42, "ann", Speed(0.5)))
        answers = []
        for _ in range(2):
            replies = list(op.session.get(keys.command_key(FLEET), payload=payload, timeout=5))
            answers += [decode_answer(r.ok.payload.to_bytes()) for r in replies if r.ok]
    assert answers == [Answer(42, 101, 1.0)] * 2
    assert leader.decided == [Speed(0.5)]


def test_a_command_the_step_loop_comes_to_late_is_refused_undecided(
    fleet: tuple[FakeLeader, dict[str, Credentials]], monkeypatch: pytest.MonkeyPatch
) -> None:
    leader, creds = fleet
    monkeypatch.setattr(operator_channel, "ANSWER_WITHIN_S", -1.0)
    with _operator(leader, creds["operator"].config) as op:
        answer = op.send(Speed(0.5))
    assert not answer.accepted and "nothing changed" in (answer.reason or "")
    assert leader.decided == []


# -- flotilla command ------------------------------------------------------------------------


def _command(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[Any, str, str]:
    try:
        code: Any = main(["command", *args])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_flotilla_command_prints_the_answer_and_exits_by_it(
    fleet: tuple[FakeLeader, dict[str, Credentials]], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    leader, creds = fleet
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    write_connection(run_dir, Connection(FLEET, (leader.endpoint,), creds["operator"].config))
    assert _command(capsys, str(run_dir), "speed", "0.5") == (
        0, "accepted: speed takes effect at step 101 (t = 1.00 s)\n", "")
    code, out, _ = _command(capsys, str(run_dir), "hold")
    assert (code, out) == (1, "refused: hold: not this one\n")
    # a leader that is not there
    gone = tmp_path / "gone"
    gone.mkdir()
    port = transport.free_tcp_port()
    write_connection(gone, Connection(FLEET, (transport.loopback_endpoint(port, tls=True),),
                                      creds["operator"].config))
    code, out, err = _command(capsys, str(gone), "--timeout", "1", "hold")
    assert code == 3 and out == "" and err.startswith("flotilla command: no answer:")


def test_flotilla_command_refuses_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (tmp_path / "wp.toml").write_text("points = [[0, 0], [0, 0]]\n")
    (tmp_path / "bad.toml").write_text("points = [[0, 0\n")
    (tmp_path / "slots.toml").write_text("duration_s = 20\n[slots]\n0 = [1.0, 1.0]\n")
    (tmp_path / "kind.toml").write_text('kind = "goto"\npoints = [[0, 0], [5, 0]]\n')
    cases = [
        ((str(run_dir), "speed", "0"), "error: speed: 0 is out of range"),
        ((str(run_dir), "speed", "fast"), "argument V: invalid float value"),
        ((str(run_dir), "waypoints", str(tmp_path / "none.toml")), "no such waypoints file"),
        ((str(run_dir), "waypoints", str(tmp_path / "bad.toml")), "not valid TOML"),
        ((str(run_dir), "waypoints", str(tmp_path / "wp.toml")), "points[1]: repeats"),
        ((str(run_dir), "waypoints", str(tmp_path / "kind.toml")), "this is a waypoints"),
        ((str(run_dir), "formation", str(tmp_path / "slots.toml")), "slots.0: the leader"),
        ((str(run_dir), "teleport"), "invalid choice"),
        ((str(run_dir), "hold"), "no operator.json"),
        ((str(tmp_path / "nowhere"), "hold"), "no such run directory or fleet file"),
        ((str(tmp_path / "wp.toml"), "hold"), "needs --scenario"),
        ((str(run_dir), "--keys", str(tmp_path), "hold"), "--keys: a run directory says it"),
        ((str(run_dir), "--timeout", "0", "hold"), "--timeout 0"),
    ]
    for args, problem in cases:
        code, out, err = _command(capsys, *args)
        assert code == 2, (args, err)
        assert out == "" and err.count("\n") == 1 and problem in err, (args, err)


def test_through_a_router_the_operator_commands_and_a_vessel_does_not(
    tmp_path: Path, paper: Scenario
) -> None:
    """Router mode: the leader and the operator are clients of the router, which relays the
    operator's query and the leader's answer, and drops a vessel's command query."""
    creds = write_fleet(tmp_path / "secrets", paper.formation, FLEET, router=True)
    endpoint = transport.loopback_endpoint(transport.free_tcp_port(), tls=True)
    router = transport.open_session(transport.ZenohOptions(
        "router", (endpoint,), (), creds["router"].config))
    leader_session = transport.open_session(transport.ZenohOptions(
        "client", (), (endpoint,), creds["leader"].config))
    decided: list[Command] = []

    def decide(command: Command) -> Record | Refused:
        decided.append(command)
        return Record(7, 0.07, command)

    channel = OperatorChannel(leader_session, FLEET, decide, tmp_path)
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            channel.serve()
            time.sleep(0.01)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        connection = Connection(FLEET, (endpoint,), creds["vessel-2"].config)
        with Operator(connection, "thief", 1.5) as op, pytest.raises(NoAnswer):
            op.send(Hold())
        assert decided == []
        connection = Connection(FLEET, (endpoint,), creds["operator"].config)
        with Operator(connection, "ann", 5.0) as op:
            answer = op.send(Hold())
        assert answer.accepted and (answer.step, answer.at_s) == (7, 0.07)
        assert decided == [Hold()]
    finally:
        stop.set()
        thread.join()
        channel.close()
        leader_session.close()
        router.close()
