"""Presence: what every follower tells the others of itself at each sensing instant
(common/wire/presence.py), the checks a receiver applies (agents/presence.py), who may send and
hear it and who links to whom for it (common/network), and the process fleet sensing each other
as `flotilla simulate` does (lockstep, to 1e-9) and on the wall clock (realtime)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import msgpack
import pytest

from flotilla.agents.presence import PresenceChannel, presence_channel, presence_problem
from flotilla.agents.vessel_log import read_stats
from flotilla.common.formation.graph import LEADER
from flotilla.common.network import access
from flotilla.common.network.placement import one_host
from flotilla.common.network.topology import topology
from flotilla.common.plant.model import VesselState
from flotilla.common.scenario.message_bounds import bounds_of
from flotilla.common.scenario.parse import parse_scenario
from flotilla.common.scenario.scenario import Scenario
from flotilla.common.simulation.fleet import simulate
from flotilla.common.simulation.vessels import LeaderStepper, make_follower
from flotilla.common.wire import keys
from flotilla.common.wire.messages import SCHEMA_VERSION, MessageError
from flotilla.common.wire.presence import (
    Presence,
    PresenceAsk,
    decode_ask,
    decode_presence,
    encode_ask,
    encode_presence,
)
from flotilla.launch.fleet.process_cmds import sensing_period
from tests.cli_helpers import flotilla, to_toml
from tests.conftest import scenario_data
from tests.test_fleet_processes import assert_equal_to_reference

P = Presence(3, 40, 0.4, (1.0, -2.0, 0.5), (0.3, -0.01, 0.2))
FLEET = "f"


@pytest.fixture(scope="module")
def crossing() -> Scenario:
    return parse_scenario(scenario_data("crossing"), "crossing")


# -- the message -----------------------------------------------------------------------------


def test_a_presence_round_trips_exactly_and_is_small() -> None:
    assert decode_presence(encode_presence(P)) == P
    tiny = P._replace(pose=(1e-300, -0.1, 2.0 ** -40), nu=(math.pi, -0.0, 123456.789))
    assert decode_presence(encode_presence(tiny)) == tiny
    assert len(encode_presence(P)) < 80


def _raw(**changes: Any) -> bytes:
    fields = dict(zip(("version", "vessel", "step", "t", "pose", "nu"),
                      (SCHEMA_VERSION, *P), strict=True)) | changes
    return msgpack.packb(list(fields.values()))


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        (b"\xc1garbage", "not msgpack"),
        (msgpack.packb({"vessel": 3}), "not a presence message"),
        (msgpack.packb(list(msgpack.unpackb(encode_presence(P)))[:5]), "array of 6 fields"),
        (msgpack.packb([*msgpack.unpackb(encode_presence(P)), 0]), "array of 6 fields"),
        (_raw(version=99), "schema version 99"),
        (_raw(version=float(SCHEMA_VERSION)), "schema version"),
        (_raw(vessel=-1), "vessel: expected a non-negative integer"),
        (_raw(vessel=True), "vessel: expected a non-negative integer"),
        (_raw(vessel=3.0), "vessel: expected a non-negative integer"),
        (_raw(step=-10), "step: expected a non-negative integer"),
        (_raw(step="40"), "step: expected a non-negative integer"),
        (_raw(t=math.inf), "t: expected a finite number"),
        (_raw(t=None), "t: expected a finite number"),
        (_raw(pose=[1.0, 2.0]), "pose: expected 3 numbers"),
        (_raw(pose=[math.nan, 0.0, 0.0]), "pose: expected a finite number"),
        (_raw(pose=[1.0, False, 0.0]), "pose: expected a finite number"),
        (_raw(nu=[0.0, -math.inf, 0.0]), "nu: expected a finite number"),
        (_raw(nu={"vx": 0.0}), "nu: expected 3 numbers"),
    ],
)
def test_every_deviation_is_rejected_with_its_reason(payload: bytes, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode_presence(payload)


def test_an_ask_round_trips_and_every_deviation_is_rejected() -> None:
    ask = PresenceAsk(2, 40, (1, 3, 4))
    assert decode_ask(encode_ask(ask)) == ask
    assert decode_ask(encode_ask(ask._replace(missing=()))) == ask._replace(missing=())
    for payload, match in (
        (b"\xc1", "not msgpack"),
        (encode_presence(P), "not a presence ask"),
        (msgpack.packb([99, 2, 40, [1]]), "schema version 99"),
        (msgpack.packb([SCHEMA_VERSION, -2, 40, [1]]), "vessel"),
        (msgpack.packb([SCHEMA_VERSION, 2, 1.5, [1]]), "step"),
        (msgpack.packb([SCHEMA_VERSION, 2, 40, 1]), "missing: expected a list"),
        (msgpack.packb([SCHEMA_VERSION, 2, 40, [1, "x"]]), "missing: expected a non-negative"),
        (msgpack.packb([SCHEMA_VERSION, 2, 40, [0] * 100_001]), "at most 100000 vessels"),
    ):
        with pytest.raises(MessageError, match=match):
            decode_ask(payload)


# -- the checks a receiver applies -----------------------------------------------------------


def test_a_presence_must_be_a_plausible_sensing_instant(crossing: Scenario) -> None:
    b = bounds_of(crossing)
    good = Presence(2, 40, 0.4, (1.0, 3.0, math.pi), (0.3, 0.0, 0.1))
    assert presence_problem(b, 10, good, 38, 5) is None
    assert presence_problem(None, 10, good, 38, 5) is None  # no bounds: only the instant
    for p, reason in (
        (good._replace(step=41, t=0.41), "step"),  # not a sensing instant
        (good._replace(step=2**40, t=2**40 * 0.01), "step"),  # beyond the run
        (good._replace(t=7.0), "time"),
        (good._replace(pose=(1e308, 3.0, 0.0)), "position"),
        (good._replace(nu=(0.0, 1e6, 0.0)), "velocity"),
        (good._replace(nu=(0.0, 0.0, 1e6)), "velocity"),
        (good._replace(step=60, t=0.6), "future"),
    ):
        assert presence_problem(b, 10, p, 38, 5) == reason, p


class _Publisher:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.sent.append(payload)


class _Session:
    """What a PresenceChannel asks of a Zenoh session: a publisher, here one that keeps what
    it is given."""

    def __init__(self) -> None:
        self.pubs: dict[str, _Publisher] = {}

    def declare_publisher(self, key: str, **_: Any) -> _Publisher:
        return self.pubs.setdefault(key, _Publisher())


def _channel(sc: Scenario, vessel: int) -> tuple[PresenceChannel, _Publisher]:
    session = _Session()
    ch = presence_channel(session, FLEET, sc.dt, sensing_period(sc),  # type: ignore[arg-type]
                          sc.formation.order, make_follower(sc, vessel))
    assert ch is not None
    return ch, session.pubs[keys.presence_key(FLEET, vessel)]


def test_a_follower_publishes_its_state_at_the_start_of_each_instant(crossing: Scenario) -> None:
    ch, pub = _channel(crossing, 2)
    assert ch.period == 10 and ch.heard == (1, 3, 4)  # the other followers: no one senses
    assert ch.before_step(3) is None and pub.sent == []  # the virtual leader; not an instant
    data = ch.before_step(10)
    assert data is not None and pub.sent == [data]
    s = crossing.followers[2].initial
    assert decode_presence(data) == Presence(2, 10, 0.1, (s.x, s.y, s.theta), (s.vx, s.vy, s.omega))
    # a state no vessel could be in is not told: the last one is, with the instant's step
    ch.follower.mem = ch.follower.mem._replace(state=VesselState(1e9, 0.0, 0.0, 0.0, 0.0, 0.0))
    again = ch.before_step(20)
    assert again is not None and decode_presence(again)[3:] == decode_presence(data)[3:]
    assert decode_presence(again)[:3] == (2, 20, 0.2)


def test_no_channel_for_the_leader_nor_where_the_filter_is_off(
    paper: Scenario, crossing: Scenario
) -> None:
    session: Any = _Session()
    order = crossing.formation.order
    assert presence_channel(session, FLEET, 0.01, 10, order, LeaderStepper(crossing)) is None
    assert presence_channel(session, FLEET, 0.01, 0, order, make_follower(crossing, 1)) is None
    assert session.pubs == {}
    assert not paper.safety.filter.on and sensing_period(paper) == 0
    assert sensing_period(crossing) == crossing.safety.sensing.period_steps(crossing.dt) == 10
    for g in access.grants(paper.formation, FLEET):
        assert not any("presence" in k for k in (*g.put, *g.subscribe)), g


def test_what_a_follower_takes_and_what_it_rejects_and_counts(crossing: Scenario) -> None:
    ch, _ = _channel(crossing, 1)
    real = Presence(2, 10, 0.1, (1.0, 3.0, math.pi), (0.1, 0.0, 0.0))
    assert ch.take(2, encode_presence(real), 10, 20) == real
    assert ch.take(2, b"\x93garbage", 10, 20) is None
    assert ch.take(2, encode_presence(real._replace(vessel=3)), 10, 20) is None
    assert ch.take(2, encode_presence(real._replace(pose=(1e300, 0.0, 0.0))), 10, 20) is None
    assert ch.take(2, encode_presence(real._replace(step=13, t=0.13)), 10, 20) is None
    assert ch.take(2, encode_presence(real._replace(step=40, t=0.4)), 10, 20) is None
    counts = {"malformed": 1, "wrong_vessel": 1, "position": 1, "step": 1, "future": 1}
    assert ch.rejected == {2: counts}
    assert ch.bad == 5 and ch.received == {2: 4}
    assert ch.stats()["rejected"] == {"2": counts}
    # taken, it is sensed as the reference senses a vessel (common.control.follower)
    ch.sense(real)
    assert set(ch.follower.contacts) == {2}


# -- who may send and hear it, who links to whom ---------------------------------------------


def test_every_follower_may_tell_its_own_presence_and_hear_every_other_one(
    crossing: Scenario,
) -> None:
    g = {x.subject: x for x in access.grants(crossing.formation, FLEET, presence=True)}
    for v in crossing.formation.followers:
        mine = g[access.subject(v)]
        assert {keys.presence_key(FLEET, v), keys.ask_key(FLEET, v)} <= set(mine.put)
        assert not any("presence" in k or "asks" in k for k in mine.put
                       if k not in (keys.presence_key(FLEET, v), keys.ask_key(FLEET, v)))
        # every follower's presence and asks, and its progress: one that says it reached an
        # instant has sent its presence of it, which is asked for again if it did not arrive
        assert {keys.presence_key(FLEET, "*"), keys.ask_key(FLEET, "*"),
                keys.progress_key(FLEET, "*")} <= set(mine.subscribe)
    # the leader puts its own presence (a real one is sensed: agents.presence; a virtual one
    # never puts it) and hears every follower's asks and progress (it sends it again, and
    # lingers for them); it senses no one: no presence heard, no ask of its own
    without = {x.subject: x for x in access.grants(crossing.formation, FLEET)}
    lead, was = g["leader"], without["leader"]
    assert set(lead.put) - set(was.put) == {keys.presence_key(FLEET, LEADER)}
    assert set(lead.subscribe) - set(was.subscribe) == {keys.ask_key(FLEET, "*"),
                                                        keys.progress_key(FLEET, "*")}
    assert set(was.put) <= set(lead.put)  # its out-neighbours' progress: in every follower's
    assert set(was.subscribe) - set(lead.subscribe) == {
        keys.progress_key(FLEET, j) for j in crossing.formation.out_neighbours(LEADER)}
    assert dataclasses.replace(lead, put=(), subscribe=()) == dataclasses.replace(
        was, put=(), subscribe=())
    assert g["launcher"] == without["launcher"] and g["observer"] == without["observer"]
    fleet_grants = list(g.values())
    acl = access.access_control(fleet_grants, access.linked(crossing.formation, fleet_grants,
                                                            "vessel-2", presence=True))
    rules = {r["id"]: r for r in acl["rules"]}
    # vessel 2 takes from vessel 3 (no neighbour of its in the graph) its own keys only
    assert rules["vessel-3/in-put"]["key_exprs"] == [
        keys.state_key(FLEET, 3), keys.telemetry_key(FLEET, 3), keys.progress_key(FLEET, 3),
        *(keys.hears_key(FLEET, 3, j) for j in crossing.formation.in_neighbours(3)),
        keys.presence_key(FLEET, 3), keys.ask_key(FLEET, 3), keys.clock_key(FLEET, 3)]
    # every follower, the launcher, the observer, and the leader, no neighbour of 2's but the
    # one whose mission announcements every follower hears (agents.mission_follow)
    assert {s["id"] for s in acl["subjects"]} == {
        "vessel-1", "vessel-2", "vessel-3", "vessel-4", "launcher", "observer", "leader"}
    leader = access.linked(crossing.formation, fleet_grants, "leader", presence=True)
    assert {x.subject for x in leader} == {"vessel-1", "vessel-2", "vessel-3", "vessel-4",
                                           "launcher", "observer",
                                           "operator"}  # the operator dials the leader


def test_with_presence_every_two_followers_are_linked_once(crossing: Scenario) -> None:
    f = crossing.formation
    placement = one_host(f, list(range(20000, 20003 + len(f.order))), "peer", True)
    port = {v: 20003 + i for i, v in enumerate(f.order)}
    graph = {frozenset((e.follower, e.neighbour)) for e in f.edges}
    followers = {frozenset((u, v)) for u in f.followers for v in f.followers if u != v}
    # every follower is linked to the leader too, for its mission announcements
    graph |= {frozenset((LEADER, v)) for v in f.followers}
    for presence in (False, True):
        topo = topology(placement, f, "peer", False, f.order, presence=presence)
        dials = [(v, u) for v, s in topo.vessels.items() for u in f.order
                 if f"tcp/127.0.0.1:{port[u]}" in s.connect]
        for v, s in topo.vessels.items():  # the graph's links first, then the others
            ins = tuple(f"tcp/127.0.0.1:{port[j]}" for j in f.in_neighbours(v))
            assert s.connect[: len(ins)] == ins
        pairs = {frozenset(d) for d in dials}
        assert len(pairs) == len(dials)  # no pair twice
        assert pairs == (graph | followers if presence else graph)


# -- the process fleet -----------------------------------------------------------------------


def _variant(tmp: Path, name: str, duration: float, **tables: dict[str, Any]) -> tuple[Path,
                                                                                       Scenario]:
    data = scenario_data(name) | {"duration": duration}
    for table, values in tables.items():
        data[table] = data.get(table, {}) | values
    path = tmp / f"{name}.toml"
    path.write_text(to_toml(data))
    return path, parse_scenario(data, name)


@pytest.mark.slow
@pytest.mark.parametrize(("name", "duration"), [("crossing", 5.0), ("head_on", 10.0)])
def test_lockstep_senses_as_simulate_does(tmp_path: Path, name: str, duration: float) -> None:
    """The pass of crossing (at 2.3 s) and head_on's (at 8 s), shortened to just after it:
    every vessel's pose, velocity and diagnostics (the filter's among them) equal the
    reference's, interpreted, to 1e-9."""
    path, sc = _variant(tmp_path, name, duration)
    assert sc.safety.filter.on
    out = tmp_path / "run"
    r = flotilla("run", str(path), "--out", str(out), "--quiet", "--viewer", "none")
    assert r.returncode in (0, 1), r.stderr
    assert_equal_to_reference(out, simulate(sc, engine="scalar"), sc.dt)
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["complete"] and doc["closest_approach"]["violation_count"] == 0
    instants = sc.steps // 10 + 1
    f = sc.formation
    leader = read_stats(out, LEADER)
    assert leader is not None and leader["presence"] is None  # a reference: no one senses it
    for v in f.followers:
        stats = read_stats(out, v)
        assert stats is not None and stats["bad_messages"] == 0, stats
        pres = stats["presence"]
        assert pres["sent"] == instants and pres["rejected"] == {}
        # every other follower heard, each instant at least once
        assert {int(j) for j in pres["received"]} == set(f.followers) - {v}
        assert min(pres["received"].values()) >= instants
        # linked to every other follower, the leader (every follower is: the operator's
        # accepted commands) and the launcher (by its first step, when it looks: it had
        # every one's presence by then)
        assert stats["zenoh_peers"] == len(f.followers) - 1 + 1 + 1


@pytest.mark.slow
def test_no_presence_traffic_with_the_filter_off(tmp_path: Path) -> None:
    path, sc = _variant(tmp_path, "crossing", 1.0, safety={"filter": False})
    out = tmp_path / "run"
    r = flotilla("run", str(path), "--out", str(out), "--quiet", "--viewer", "none")
    assert r.returncode in (0, 1), r.stderr
    assert_equal_to_reference(out, simulate(sc, engine="scalar"), sc.dt)
    for v in sc.formation.order:
        stats = read_stats(out, v)
        assert stats is not None and stats["presence"] is None
        # the graph's links and the launcher's, and those of the leader with every follower
        # (the operator's accepted commands): a vessel waits for none of those before it
        # steps, and a short run may have looked at its peers (every tenth progress report)
        # before the last came up
        graph = {*sc.formation.in_neighbours(v), *sc.formation.out_neighbours(v)}
        near = graph | (set(sc.formation.followers) if v == LEADER else {LEADER})
        assert len(graph) + 1 <= stats["zenoh_peers"] <= len(near) + 1, v


@pytest.mark.slow
@pytest.mark.serial
def test_realtime_crossing_with_a_sensing_latency_keeps_every_pair_apart(tmp_path: Path) -> None:
    """crossing on the wall clock, every sample known 100 ms after its instant: the filter
    works on what arrived, aged, and no pair comes closer than the safety distance."""
    path, sc = _variant(tmp_path, "crossing", 5.0, sensing={"latency_ms": 100.0})
    out = tmp_path / "run"
    r = flotilla("run", str(path), "--clock", "realtime", "--out", str(out), "--quiet",
                 "--viewer", "none", "--no-recording")
    assert r.returncode in (0, 1), r.stdout + r.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["complete"]
    approach = doc["closest_approach"]
    assert approach["violation_count"] == 0, approach
    assert approach["pairs"]["1-2"]["distance_m"] > sc.safety.safety_distance_m
    for v in sc.formation.followers:
        stats = read_stats(out, v)
        assert stats is not None
        pres = stats["presence"]
        assert pres["rejected"] == {} and stats["bad_messages"] == 0, stats
        # best effort: (nearly) every instant of every other follower arrived
        assert {int(j) for j in pres["received"]} == set(sc.formation.followers) - {v}
        assert min(pres["received"].values()) >= 0.9 * (sc.steps // 10 + 1), pres
